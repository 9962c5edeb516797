"""Teachers: oracles on the true state and the simulated corrective teacher."""

from studio.learners.base import Correction as Correction
from studio.teachers.oracles import ORACLES as ORACLES
from studio.teachers.oracles import check_oracle as check_oracle
from studio.teachers.oracles import load_oracle as load_oracle
from studio.teachers.simulated import SimulatedTeacher as SimulatedTeacher
