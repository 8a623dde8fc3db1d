"""mjxcoach entrypoint: `python train.py [STAGE] [--preset P] [--set key=value ...]`.

The command line lives in ``mjxcoach.cli`` (installed as the ``mjxcoach`` console script too).
"""

import sys

from mjxcoach.cli import main

if __name__ == "__main__":
    sys.exit(main())
