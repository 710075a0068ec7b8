"""`python -m service.cli`: the `dexsafe` command."""

import sys

from service.cli.main import main

sys.exit(main())
