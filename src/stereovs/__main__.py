import sys

from stereovs.cli.main import main

sys.exit(main())
