//! Placeholder: two-manifold repair of the base mesh (filled in by its implementation).
