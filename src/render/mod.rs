//! fv-render execution stages, in pipeline order.
