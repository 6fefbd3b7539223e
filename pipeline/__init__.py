"""tearsheet pipeline: scene loading, the FEM fracture simulation and texture baking."""
