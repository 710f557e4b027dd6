"""Controllers behind one interface (`Controller`: ``init`` and ``step``), and the registry
(`ambujax.controllers.registry`) through which the design tools find them by name.

Each controller module registers its `ControllerSpec` when it is imported; the names are
``passive``, ``skyhook``, ``sof`` (static output feedback), ``pole``, ``lqr``, ``mrac``
``sof_mrac`` (the output feedback with an MRAC augmentation), and ``sof_preview`` and
``sof_mrac_preview`` (those two with a wheelbase-preview feedforward). Adding a controller is one module and
one import line here (or, from outside the package, one `register` call).
"""

from .base import Controller as Controller
from .base import FrontEnd as FrontEnd
from .registry import ControllerSpec as ControllerSpec
from .registry import Tunable as Tunable
from .registry import get as get
from .registry import names as names
from .registry import register as register
from .registry import unregister as unregister
from .passive import Passive as Passive
from .skyhook import Skyhook as Skyhook
from .output_feedback import OutputFeedback as OutputFeedback
from .design_model import DesignModel as DesignModel
from .design_model import design_model as design_model
from .state_feedback import LQR as LQR
from .state_feedback import PolePlacement as PolePlacement
from .mrac import MRAC as MRAC
from .mrac import MRACState as MRACState
from .augmented import AugmentedMRAC as AugmentedMRAC
from .preview import Preview as Preview
from .preview import RoadEstimator as RoadEstimator
from .preview import WithPreview as WithPreview
