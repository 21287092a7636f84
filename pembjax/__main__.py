import sys

from pembjax.cli import main

sys.exit(main())
