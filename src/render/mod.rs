//! fv-render execution stages, in pipeline order.

pub mod film;
pub mod shade;
pub mod tf;
pub mod warp;
