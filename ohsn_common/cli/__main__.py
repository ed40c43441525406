"""`python -m ohsn_common.cli`: the same as the `ohsn` entry point."""

import sys

from ohsn_common.cli import main

sys.exit(main())
