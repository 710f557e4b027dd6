"""Controllers behind one interface (`Controller`: ``init`` and ``step``)."""

from .base import Controller as Controller
from .passive import Passive as Passive
from .skyhook import Skyhook as Skyhook
from .design_model import DesignModel as DesignModel
from .design_model import design_model as design_model
from .mrac import MRAC as MRAC
from .mrac import MRACState as MRACState
from .state_feedback import LQR as LQR
from .state_feedback import PolePlacement as PolePlacement
