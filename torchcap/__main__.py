"""``python -m torchcap``: the ``torchcap`` command."""

import sys

from torchcap.cli import main

sys.exit(main())
