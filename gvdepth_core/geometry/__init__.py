"""The camera and its maths: the pinhole camera over the ground plane (``camera``) and rigid transforms
(``transforms``), both numpy only, and the batched torch formulas that tie pixels, depth and the ground plane
(``formulas``: the canonical maps and the Vertical Canonical Transform). Import the module you need: this package
imports nothing, so the inference path stays torch-free."""
