"""What the tools show: figures (`plots`: ride trajectories, transmissibility, `save_figure`),
the optimizer's results (`optimize`: design files, convergence figure, tables), Pareto fronts
(`pareto`), sweep heat maps (`heatmap`) and the sensitivity report (`sensitivity`: tornado
figures, summary, Markdown, HTML, JSON)."""

from . import heatmap as heatmap
from . import optimize as optimize
from . import pareto as pareto
from . import plots as plots
from . import sensitivity as sensitivity
