"""Signal conditioning, pure numerics (thesis §5.2.3, Appendix C.1, C.3).

- :mod:`.reflexes`: missed reflexes of the 10 Hz speed sensors repaired (at ingest);
- :mod:`.held`: a sample-and-hold channel's readings joined by straight lines;
- :mod:`.butterworth`: the zero-phase Butterworth low-pass (kernel in :mod:`._cascade`);
- :mod:`.chain`: the filter stage's chain for one run: joined readings, zero-phase filter,
  decimation and trims.

Nothing here knows files or configs; :mod:`hstid.stages` wires it to artifacts. The package
imports none of its modules, so the ingest path's :mod:`.reflexes` loads neither scipy nor numba.
"""
