"""The emulator's own rig physics: a lumped network (:mod:`.driveline`), its exact
piecewise-affine integrator (:mod:`.stepper`) and the rig's parameters and structure
(:mod:`.rig`). Independent of the twin's model, parameter files and solvers by design."""
