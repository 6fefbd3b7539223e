"""Geometrically nonlinear Kirchhoff–Love thin shell of the sheet (issue 13): elastic energies with
exact gradients and Hessians (St. Venant–Kirchhoff CST membrane, libshell's midedge-director "tan"
bending), vectorized over faces. Modules: topology (edges, faces across edges, carrying edge dofs),
membrane, bending, energy (ShellEnergy: the total, its derivatives and their sparse assembly).
"""
