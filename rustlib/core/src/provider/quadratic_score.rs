//! Placeholder: the closed-form test score provider (filled in by its implementation).
