"""``python -m mjx_attack.train``: see :mod:`mjx_attack.train.cli`."""

import sys

from mjx_attack.train.cli import main

if __name__ == "__main__":
  sys.exit(main())
