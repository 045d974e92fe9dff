"""The engine: from a study file to a complete, resumable HDF5 file.

:mod:`study` (study files, their values checked by :mod:`checks`) → :mod:`plan` (axes, work list, blocks) → :mod:`blocks` (one
compiled, device-sharded block) → :mod:`sweep` (the local loop, or :mod:`cluster` on Dask)
→ :mod:`store` (HDF5 layout). :mod:`record` runs one recorded trial; :mod:`progress` and
:mod:`devices` are the run's surroundings.
"""
