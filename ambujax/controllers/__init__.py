"""Controllers behind one interface (`Controller`: ``init`` and ``step``)."""

from .base import Controller as Controller
from .passive import Passive as Passive
from .skyhook import Skyhook as Skyhook
