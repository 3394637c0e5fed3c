import sys

from slicefem.cli import main

sys.exit(main())
