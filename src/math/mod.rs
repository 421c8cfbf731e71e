//! The ground floor: 3×3 linear algebra the scene, physics, render and train modules share.
//!
//! `svd` holds a robust 3×3 SVD (scalar, f64 and an 8-lane batch) and the polar decomposition;
//! `symmetric` the six-number symmetric matrices covariances are stored as. Pure, and it imports
//! nothing of the crate.

pub mod svd;
pub mod symmetric;

pub use symmetric::Covariance;
