"""The missile and its dynamics: what the stand does, whatever anyone estimates.

- :mod:`.missile`: missile definitions (TOML, RASP ``.eng``), SI inside;
- :mod:`.model`: the CasADi equations of motion and one integrator step;
- :mod:`.integrator`: panels, substeps and dense output, looped in C (``_driver.c``);
- :mod:`._compiled`: the model compiled to C once and cached;
- :mod:`.simulation`: runs, tracks, states and sensitivities; the stepping model.

Nothing here imports estimation, planning or the command line.
"""
