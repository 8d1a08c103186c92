"""Training and scoring: the refinement's trainer (``refinement``), the roof network's (``roofnet``),
evaluation on a prepared dataset (``evaluate``) and the metrics (``metrics``)."""
