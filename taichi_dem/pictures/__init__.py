"""Pictures layer: everything drawn from run and cells files.

* ``render`` — offscreen force-chain frames (numpy rasteriser, Fig. 3), ``FrameWriter``, animation.
* ``figures`` — the paper's Figs. 2-12 (matplotlib Agg) from ``RunData``.
* ``report`` — the self-contained HTML report (metadata, per-step table, every figure).
"""
