//! The animation model (Sec. 4.2): per-frame root transform and local joint
//! rotations, FK in root space, Eq. 8's root-factored LBS and the
//! post-skinning correction network.
