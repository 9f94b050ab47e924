"""rockfrac_fx: FEniCSx solvers for 3D mixed-mode fracture growth in rock (VMIB, damage, EPM)."""

__version__ = "0.1.0"
