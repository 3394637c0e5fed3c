"""``python -m slicefem`` is the ``slicefem`` command."""

import sys

from slicefem.cli import main

sys.exit(main())
