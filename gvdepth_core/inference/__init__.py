"""What the node runs on every frame, and nothing it does not: the predictor (``predictor``) over a self-describing
checkpoint (``checkpoint``), its exported and INT8 graphs (``export``, ``quantize``), the input's resolution
(``resolution``) and rectification (``rectify``), the uncertainty gate (``gate``), the layout prior
(``layout_prior``), the obstacle scan (``scan``) and the depth colour image (``colour``). Torch-free at run time
from a cached graph; nothing here imports training or evaluation code."""
