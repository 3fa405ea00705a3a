import sys

from lyapgrid.cli import main

sys.exit(main())
