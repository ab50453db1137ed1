"""System identification: the paper's model (eq. 3–5) fitted from a rig's own runs (section 3)."""
