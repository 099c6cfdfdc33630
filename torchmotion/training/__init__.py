"""torchmotion.training (see DESIGN.md section 2)."""
