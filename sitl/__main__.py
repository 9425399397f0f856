import os
import sys

from .runner import standalone

code = standalone()
# Everything it wrote is closed by now (its links, logs, signing state). The interpreter's own
# teardown (numba's compiler above all) would take a third of a second more, which every program
# stopping it waits for.
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
