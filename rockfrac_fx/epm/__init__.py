"""Element partition method: flaw geometry, cut tetrahedra, contact on partition faces."""
