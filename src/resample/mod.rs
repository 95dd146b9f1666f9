//! Spatial-domain reconstruction kernels (Möller et al. 1998) and their analytic derivatives.
