"""Reading and writing: nozzle tracks and test-stand logs (CSV), and safe file output.

- :mod:`.track`: the track and log CSV of CONVENTIONS.md, read in a stream, with
  one-line errors naming the file and line;
- :mod:`.fileio`: outputs written whole or not at all, never over an input.

This layer knows files and units, not the physics.
"""
