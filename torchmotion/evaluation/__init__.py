"""torchmotion.evaluation (see DESIGN.md section 2)."""
