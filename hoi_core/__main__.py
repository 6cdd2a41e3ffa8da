import sys

from hoi_core.cli.main import main

sys.exit(main())
