import sys

from ifi_client.tools.web import main

sys.exit(main())
