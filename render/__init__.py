"""The Mitsuba 3 stage of tearsheet: variant choice, the paper BSDF, scene assembly from the step
mesh and texture set, frame rendering to EXR, previews, image diff and the test references.

Entry point: `python -m render {frame,preview,diff,references} ...` (see `render.cli`)."""
