import sys

from companion.cli import main

# guarded: a Dask LocalCluster's worker processes are spawned, and import the main module
if __name__ == "__main__":
    sys.exit(main())
