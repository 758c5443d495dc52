import sys

from flightrl.cli import main

sys.exit(main())
