"""The design problem: design spaces over any registered controller (`space`), the scenarios a
design is judged on (`scenarios`), the one evaluation pipeline every tool uses
(`evaluate`: values -> vehicle and controller -> rides -> metrics -> margins -> objective) and the
files that hold one design (`files`), and the uncertainty set a design can be asked to hold over
(`uncertainty`).

Words: a **design** is one point of a design space — the values of its variables, physical
parameters by their `ambujax.Params` path and the controller's tunables as ``NAME.FIELD``; it is
what a design file holds and what `ambujax.analysis.sweep.Case.design` takes. A model-based
controller's **design model** (`ambujax.controllers.DesignModel`, the field ``design`` of
`ambujax.MRAC`, `ambujax.LQR` and `ambujax.PolePlacement`) is something else: the nominal linear
model of the compartment it is designed on."""

from .evaluate import COMFORT as COMFORT
from .evaluate import CONSTRAINT_NAMES as CONSTRAINT_NAMES
from .evaluate import CONSTRAINTS as CONSTRAINTS
from .evaluate import SMOOTH_TAU as SMOOTH_TAU
from .evaluate import Constraint as Constraint
from .evaluate import OBJECTIVES as OBJECTIVES
from .evaluate import Problem as Problem
from .evaluate import check_design as check_design
from .evaluate import check_margin as check_margin
from .evaluate import constraint as constraint
from .evaluate import final_check as final_check
from .evaluate import make_problem as make_problem
from .evaluate import objective_weights as objective_weights
from .evaluate import ride_limits as ride_limits
from .evaluate import ride_outputs as ride_outputs
from .evaluate import smooth_max as smooth_max
from .files import design_toml as design_toml
from .files import read_design as read_design
from .files import design_point as design_point
from .files import start_values as start_values
from .scenarios import DEFAULT_SCENARIOS as DEFAULT_SCENARIOS
from .scenarios import Scenario as Scenario
from .scenarios import ScenarioBatch as ScenarioBatch
from .scenarios import scenario_batch as scenario_batch
from .space import DEFAULT_CONTROLLER as DEFAULT_CONTROLLER
from .space import DesignSpace as DesignSpace
from .space import Variable as Variable
from .space import controller_variable as controller_variable
from .space import default_variables as default_variables
from .space import design_space as design_space
from .space import hardware_variables as hardware_variables
from .space import resolve as resolve
from .uncertainty import SENSOR_ERRORS as SENSOR_ERRORS
from .uncertainty import UncertaintySet as UncertaintySet
