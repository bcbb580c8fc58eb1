#!/usr/bin/env python
"""The paper's figures from run files: ``viz/make_figures.py RUN.h5 [RUN2.h5 ...] --out DIR``."""
import sys

from taichi_dem.pictures.figures import main

if __name__ == "__main__":
    sys.exit(main())
