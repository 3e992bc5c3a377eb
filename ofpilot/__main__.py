import sys

from ofpilot.cli import main

sys.exit(main())
