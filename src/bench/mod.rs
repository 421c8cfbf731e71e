//! The lattice deformation benchmark of the paper (Sec. 4.2, Table 1): Gaussians trained on an
//! undeformed object are deformed with the lattice that deformed the object in Blender, rendered
//! from the test cameras and scored against Blender's renders of the deformed object.
//!
//! `lattice` reads the lattice files and evaluates Blender's map and its deformation gradient,
//! `rows` deforms Gaussians the way each method of the table does (through
//! `physics::kinematics`), `score` renders and scores one operator's rows, `strip` draws the
//! comparison images, `report` lays out `table.md`, `results.json`, the CSV files and the plots and
//! compares results with a baseline, `inputs` finds a dataset's operators and shading and hashes
//! what training reads, and `training` resolves each dataset's training settings (`--for`).
//!
//! Pure apart from `lattice::load` and the `inputs` functions that read a dataset's files; the
//! command (`cli::bench`) trains, writes the report folder and draws progress.

pub mod inputs;
pub mod lattice;
pub mod report;
pub mod rows;
pub mod score;
pub mod strip;
pub mod training;

pub use lattice::{Interpolation, Lattice, LatticeError};
pub use rows::{LatticeAtGaussians, Row};
