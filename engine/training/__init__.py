"""Training and scoring: the loop both trainers share (``loop``) and their settings (``settings``), the
refinement's trainer (``refinement``), the roof network's (``roofnet``), evaluation on a prepared dataset
(``evaluate``) and the metrics (``metrics``)."""
