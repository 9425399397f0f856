import sys

from .runner import standalone

sys.exit(standalone())
