"""Run one ``robotstack`` command line once told to, with its imports done beforehand.

``python hil_gated_cli.py joyunit drive --v 0.3 ...`` imports the CLI and the modules the
``joyunit`` commands load, prints ``LOADED``, waits for a line on stdin, then runs
``robotstack.cli.main:main`` (what the ``robotstack`` console script runs) with the given
arguments, unchanged. Inside ``tools/hil-vm`` a CLI process needs 1-2 minutes to import on a
loaded host; gating lets the HIL test start every CLI peer at once and still order them (the
simulator must publish before the driver's watchdog starts, the recorder must listen before
the drive moves).
"""

from __future__ import annotations

import sys

import robotstack.cli.joyunit  # imported for its import time only
import robotstack.runtime.assembly  # noqa: F401  (drive's build_driver imports it lazily)
from robotstack.cli.main import main

if __name__ == "__main__":
    print("LOADED", flush=True)
    sys.stdin.readline()
    sys.argv = ["robotstack", *sys.argv[1:]]
    main()
