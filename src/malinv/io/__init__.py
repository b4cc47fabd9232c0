"""Reading and writing: nozzle tracks and test-stand logs, and safe file output.

- :mod:`.samples`: the :class:`~.samples.Track` in SI and the checks every source
  goes through (files, arrays, pandas DataFrames);
- :mod:`.track`: the track and log CSV of CONVENTIONS.md (read in a stream, with
  one-line errors naming the file and line), :func:`~.track.read_track` for CSV and
  TDMS, and the CSV writers;
- :mod:`.tdms`: TDMS logs (NI LabVIEW), with npTDMS (``malinv[tdms]``);
- :mod:`.columns`: column maps and lab profiles, for the lab's own column names;
- :mod:`.sources`: inputs opened safely (regular files and standard input, a size
  limit, never blocking on a FIFO);
- :mod:`.fileio`: outputs written whole or not at all, never over an input, and ``-``
  for standard output.

This layer knows files and units, not the physics.
"""
