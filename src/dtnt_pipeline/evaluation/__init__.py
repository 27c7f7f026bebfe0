"""Evaluation of written predictions (`dtnt evaluate`) and the selector ablation (`dtnt ablation`)."""
