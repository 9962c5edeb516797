"""The world model, the policy head and the one-step actor."""

from studio.model.network import Actor as Actor
from studio.model.network import LSTMState as LSTMState
from studio.model.network import Network as Network
