# Dask configuration for the workers of `flexjoint sweep` on a cluster (a Dask config file, not
# a ROS parameter file): `DASK_CONFIG=config/dask dask worker ...` reads it. The nanny then
# leaves MALLOC_TRIM_THRESHOLD_ out of its workers' environment, as the LocalCluster of
# `flexjoint sweep` does (flexjoint_tools.sweep.GLIBC_TUNING): a fixed trim threshold fixes
# glibc's mmap threshold too, and every array of a run's samples is then mmapped and paged in
# anew (the metrics of a run took 2.4x their time). Environment variables cannot unset it (Dask
# lowercases their keys).
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
