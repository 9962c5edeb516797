"""Image-observation environments: the paper's task variants and any gymnasium id."""

from studio.envs.tasks import EPISODE_STEPS as EPISODE_STEPS
from studio.envs.tasks import TASKS as TASKS
from studio.envs.tasks import make_env as make_env
from studio.envs.wrappers import ImageObservation as ImageObservation
from studio.envs.wrappers import to_observation as to_observation
from studio.envs.wrappers import to_uint8 as to_uint8
