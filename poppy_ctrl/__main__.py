import sys

from poppy_ctrl.cli import main

sys.exit(main())
