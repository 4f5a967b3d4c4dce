//! See loss/mod.rs.
