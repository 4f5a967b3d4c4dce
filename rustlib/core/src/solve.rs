//! Sparse linear algebra for the model sheet's Jacobian-field deformation
//! (paper 003 Sec. 5.2): sparse matrices, a sparse Cholesky factorisation
//! with a reverse Cuthill-McKee fill-reducing ordering (factor once, solve
//! many), conjugate gradients as its twin, the per-face gradient operator of a
//! triangle mesh and the Poisson solve from per-face Jacobians with its
//! adjoint; and small dense quadratic programs over the simplex (skin-weight
//! solves).

pub mod cg;
pub mod cholesky;
pub mod poisson;
pub mod simplex_qp;
pub mod sparse;

pub use cg::conjugate_gradient;
pub use cholesky::{reverse_cuthill_mckee, SparseCholesky};
pub use poisson::{face_gradients, face_jacobians, PoissonSystem};
pub use sparse::{CooMatrix, CsrMatrix};
