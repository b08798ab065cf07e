//! The paper's classical Switcher baselines (Sec. IV-C).
//!
//! - Keypoint matching: oriented FAST corners with rotated BRIEF descriptors ([`orb`]) per
//!   training image, stored per class; a query is scored against each class by the inliers
//!   of a RANSAC homography ([`homography`]) to its best-matching training image
//!   ([`keypoint`]).
//! - AEGP ([`aegp`]): an [`autoencoder`] trained on the window's images compresses each
//!   frame to a latent code, and a Gaussian process over the codes ([`gp`]) decides.
//!
//! Written for this project from the published methods (Rosten & Drummond 2006; Rublee et
//! al. 2011; Hartley & Zisserman's normalised DLT; Kingma & Ba 2015; Rasmussen & Williams
//! 2006), no code taken from OpenCV or a GP library.

#![warn(missing_docs)]

pub mod aegp;
pub mod autoencoder;
pub mod gp;
pub mod homography;
pub mod keypoint;
pub mod orb;

pub use aegp::{AegpClassifier, AegpConfig, AegpError, AegpPrediction};
pub use keypoint::{KeypointClassifier, KeypointConfig};
