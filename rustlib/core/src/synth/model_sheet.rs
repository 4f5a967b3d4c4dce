//! Placeholder: synthetic model sheets with known answers (filled in by its implementation).
