import os
import sys

from rd_jax.cli import INTERRUPTED, main

status = main()
if status == INTERRUPTED:
    # The interrupted computation may still run on XLA's threads, and tearing the runtime down
    # under it can crash the interpreter's exit (SIGSEGV, seen after Ctrl-C in `train`):
    # leave without the teardown; the atomic writers already discarded their files.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
raise SystemExit(status)
