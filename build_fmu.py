"""Build every FMU of fmu_src/ into fmus/ (or the folder given): same as ``fdi build``."""
import sys

from fdi.cli import main

if __name__ == "__main__":
    sys.exit(main(["build"] + sys.argv[1:]))
