//! Visual features: scale space, interest points, local descriptors and presence tests.
