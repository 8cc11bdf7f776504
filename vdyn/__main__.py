import sys

from vdyn.cli import main

sys.exit(main())
