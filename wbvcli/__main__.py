import sys

from wbvcli.entry import main   # first: holds the signals before the heavy imports

sys.exit(main())
