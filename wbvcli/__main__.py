import sys

from wbvcli.main import main

sys.exit(main())
