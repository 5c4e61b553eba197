"""Batch jobs at scale: the closed loop over grids and parameter draws, and resumable stores.

``closed_loop``  the chunk function of closed-loop batches (basin, Monte Carlo) on the generated C
``basin``        the region of attraction on the cylinder S¹×R
``montecarlo``   robustness under parameter uncertainty (seeded draws, Wilson intervals)
``store``        Zarr stores of sweeps, written chunk by chunk and resumable

Chunks run on threads or Dask through `furutagen.core.executor`.

May import: `furutagen.core`, `model`, `sim`, `analysis`, `control`, `identify`, `codegen`.
"""
