"""torchmotion.datasets (see DESIGN.md section 2)."""
