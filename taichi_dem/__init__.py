"""taichi-dem: 2D DEM of cohesive discs (DLVO + linear spring-dashpot-slider) on Taichi.

Importing this package never calls ``ti.init``; use :func:`taichi_dem.engine.backend.init`.
"""

__version__ = "0.1.0"
