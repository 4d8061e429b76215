"""Layer 1: the physical cell in PyBullet (world, parts, bin, clutter, arm, tools, SE(3))."""
