"""Population studies: sweep patients, controllers' gains and disturbances on Dask (``tractionlab sweep``).

:mod:`~tractionlab.sweep.spec` reads the sweep file, :mod:`~tractionlab.sweep.population` draws the
patients, :mod:`~tractionlab.sweep.work` runs one chunk of them on the compiled core,
:mod:`~tractionlab.sweep.store` writes and reads the Parquet files, :mod:`~tractionlab.sweep.cluster`
runs a whole sweep on a Dask cluster, :mod:`~tractionlab.sweep.summary` and
:mod:`~tractionlab.sweep.figures` summarise it. Dask and pyarrow (the ``sweep`` extra) are
imported only when a sweep runs or its files are read.
"""
