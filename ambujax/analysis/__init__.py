"""The design tools, each evaluating designs through `ambujax.design`: the constrained optimizer
(`optimize`), trade-off fronts over a hardware limit (`pareto`), sensitivity reports
(`sensitivity`), the robustness check of a design (`robustness`), the non-causal bound of a
design problem (`bound`), sweeps over grids and Latin hypercubes sharded across devices
(`sweep`) and the reproduction of the source paper's study (`reproduce`)."""

from . import bound as bound
from . import optimize as optimize
from . import pareto as pareto
from . import reproduce as reproduce
from . import robustness as robustness
from . import sensitivity as sensitivity
from . import sweep as sweep
