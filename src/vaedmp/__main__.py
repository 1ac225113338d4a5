import sys

from vaedmp.cli import main

sys.exit(main())
