"""`python -m dany`: the same as the `dany` command."""

import sys

from dany.live.cli import main

if __name__ == "__main__":  # not when a spawned process (the live window) imports it
    sys.exit(main())
