import sys

from swarm_emu.cli import main

sys.exit(main())
