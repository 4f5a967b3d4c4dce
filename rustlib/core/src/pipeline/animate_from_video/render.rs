//! Differentiable colour and silhouette renders of the animated mesh.
