"""ambujax: differentiable design of active vibration isolation for ambulance compartments.

**Precision is the caller's choice.** Importing ambujax changes no JAX setting (it adds one
XLA:CPU flag, below). Call `use_float64` first (before creating any arrays) to run in float64,
as the command line, the studies, the benchmarks and the tests do; without it, JAX's default
float32 applies.
`simulate` runs in either (its `dtype` defaults to JAX's default float type); the design
problem (`make_problem`: the optimizer, Pareto fronts, sensitivity) needs float64 — gradient
checks, finite differences and bitwise resume are float64 properties — and refuses to start
without it, naming the fix.

**Loops as single kernels.** Importing ambujax adds one option to the ``XLA_FLAGS`` environment
variable, before JAX starts its backend: XLA:CPU then compiles each small ``while`` loop — a
ride's closed loop — as one kernel instead of dispatching its operations one by one, which makes
rides on a CPU faster with the same results to rounding. Import ambujax before running any JAX
computation for it to apply; ``AMBUJAX_LOOP_KERNELS=0`` turns it off, and `loop_kernels` says
whether it applies (`ambujax._xla.LOOP_KERNEL_BYTES`).
"""

from . import _xla as _xla_setup

_xla_setup.request_loop_kernels()  # before anything that could start JAX's backend

import jax as _jax  # noqa: E402


def use_float64() -> None:
    """Switch JAX to 64-bit mode for this process (``jax_enable_x64``), so that ambujax's
    simulations, gradients and design tools run in float64. Call it once, before creating any
    arrays: arrays made earlier keep their float32 dtype. Equivalent to setting the environment
    variable ``JAX_ENABLE_X64=1`` before starting Python."""
    _jax.config.update("jax_enable_x64", True)


from . import analysis as analysis  # noqa: E402
from . import comfort as comfort  # noqa: E402
from . import controllers as controllers  # noqa: E402
from . import design as design  # noqa: E402
from . import model as model  # noqa: E402
from . import modes as modes  # noqa: E402
from . import params as params  # noqa: E402
from . import io as io  # noqa: E402
from . import report as report  # noqa: E402
from . import road as road  # noqa: E402
from . import interop as interop  # noqa: E402
from .comfort import weighting_response as weighting_response  # noqa: E402
from .controllers import Controller as Controller  # noqa: E402
from .controllers import Passive as Passive  # noqa: E402
from .controllers import Skyhook as Skyhook  # noqa: E402
from .controllers import OutputFeedback as OutputFeedback  # noqa: E402
from .controllers import MRAC as MRAC  # noqa: E402
from .controllers import AugmentedMRAC as AugmentedMRAC  # noqa: E402
from .controllers import LQR as LQR  # noqa: E402
from .controllers import PolePlacement as PolePlacement  # noqa: E402
from .controllers import ControllerSpec as ControllerSpec  # noqa: E402
from .controllers import Tunable as Tunable  # noqa: E402
from .controllers import register as register_controller  # noqa: E402
from .design import Scenario as Scenario  # noqa: E402
from .design import design_space as design_space  # noqa: E402
from .design import make_problem as make_problem  # noqa: E402
from .interop import to_pandas as to_pandas  # noqa: E402
from .interop import to_statespace as to_statespace  # noqa: E402
from .interop import to_xarray as to_xarray  # noqa: E402
from .model import build_model as build_model  # noqa: E402
from .model import state_space as state_space  # noqa: E402
from .modes import modes as modal_analysis  # noqa: E402
from .modes import transmissibility as transmissibility  # noqa: E402
from .params import Params as Params  # noqa: E402
from .params import load_case as load_case  # noqa: E402
from .params import table5 as table5  # noqa: E402
from .params import with_payload as with_payload  # noqa: E402
from .road import ISO8608 as ISO8608  # noqa: E402
from .road import Composite as Composite  # noqa: E402
from .road import SampledProfile as SampledProfile  # noqa: E402
from .road import Step as Step  # noqa: E402
from .road import WattHump as WattHump  # noqa: E402
from .road import load_profile_csv as load_profile_csv  # noqa: E402
from .simulation import Trajectory as Trajectory  # noqa: E402
from .simulation import ride_metrics as ride_metrics  # noqa: E402
from .simulation import ride_status as ride_status  # noqa: E402
from .simulation import simulate as simulate  # noqa: E402
from .simulation import LoadChange as LoadChange  # noqa: E402
from .simulation import LoadSchedule as LoadSchedule  # noqa: E402
from .simulation import SensorNoise as SensorNoise  # noqa: E402
from ._xla import compiler_options as compiler_options  # noqa: E402
from ._xla import loop_kernels as loop_kernels  # noqa: E402

__version__ = "0.1.0"
