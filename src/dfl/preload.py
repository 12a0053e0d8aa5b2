"""The last module :mod:`dfl.torchrun`'s fork server imports, after the silo's own module (``dfl.silo``/``dfl.sfl``).

Importing it ends the fork server's preparation: what was imported is frozen for the garbage
collector (so the silos' collectors never walk, and so never copy, those pages), and the time the
fork server took (its interpreter's start and every import) is left in ``DFL_PRELOAD_S`` for the
silos it forks, whose process reports quote it (``dfl.silo.preloaded``).
"""

import gc
import os
import time

import psutil

gc.collect()
gc.freeze()
os.environ["DFL_PRELOAD_S"] = f"{time.time() - psutil.Process().create_time():.3f},{time.process_time():.3f}"
