//! fv-prep: PrepPlan + the out-of-core forward real 3D FFT into a `.fvs` file.
