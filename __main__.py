"""`python -m dany`: the same as the `dany` command."""

import sys

from dany.live.cli import main

sys.exit(main())
