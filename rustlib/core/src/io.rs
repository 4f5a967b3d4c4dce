//! See DESIGN.md section 2 for what this module holds.
