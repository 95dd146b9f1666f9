//! Synthetic volumes (fv-synth) and their exact functions (the `--analytic` ground truth).
