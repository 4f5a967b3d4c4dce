//! Placeholder: filled in by the stage's implementation.
