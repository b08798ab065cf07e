//! The paper's classical Switcher baseline (Sec. IV-C): keypoint matching. Oriented FAST
//! corners with rotated BRIEF descriptors ([`orb`]) per training image, stored per class; a
//! query is scored against each class by the inliers of a RANSAC homography
//! ([`homography`]) to its best-matching training image ([`keypoint`]).
//!
//! Written for this project from the published methods (Rosten & Drummond 2006; Rublee et
//! al. 2011; Hartley & Zisserman's normalised DLT), no code taken from OpenCV.

#![warn(missing_docs)]

pub mod homography;
pub mod keypoint;
pub mod orb;

pub use keypoint::{KeypointClassifier, KeypointConfig};
