//! Numerics without domain types: the root finder ([`root`]) and the 1-D minimisers
//! ([`minimise`]) that the analysis, the designs and the identification share.

pub mod minimise;
pub mod root;

pub use minimise::{brent_min, brent_min_from, golden_min};
pub use root::{bisect_boundary, find_root};
pub mod dare;
pub mod qp;
