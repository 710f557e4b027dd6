"""What the tools show: figures (`plots`: ride trajectories, transmissibility, `save_figure`)
and the sensitivity report (`sensitivity`: tornado figures, summary, Markdown, HTML, JSON)."""

from . import plots as plots
from . import sensitivity as sensitivity
