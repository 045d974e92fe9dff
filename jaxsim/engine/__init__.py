"""The engine: from a study file to a complete, resumable HDF5 file.

:mod:`study` (study files, their values checked by :mod:`checks`) → :mod:`plan` (axes, work
list, blocks) → :mod:`blocks` (one compiled, device-sharded block) → :mod:`sweep` (the local
loop, or :mod:`cluster` on Dask) → :mod:`store` (opening and checking files) over one module
per kind of file (:mod:`sweep_file`, :mod:`edge_file`, :mod:`falsify_file`) and what they
share (:mod:`layout`). :mod:`record` runs one recorded trial; :mod:`progress` and
:mod:`devices` are the run's surroundings.
"""
