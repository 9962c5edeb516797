"""Learning rules on one small interface, and the world-model trainer they share."""

from studio.learners.base import Learner as Learner
from studio.learners.base import PolicyStep as PolicyStep
from studio.learners.dagger import DAgger as DAgger
from studio.learners.dcoach import DCoach as DCoach
from studio.learners.dcoach import corrected_action as corrected_action
from studio.learners.factory import make_learner as make_learner
from studio.learners.hg_dagger import HGDAgger as HGDAgger
from studio.learners.world_model import WorldModelTrainer as WorldModelTrainer
