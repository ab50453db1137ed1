"""Rig descriptions: what a rig's joints are, shipped (the paper's testbed) or a lab's own."""
