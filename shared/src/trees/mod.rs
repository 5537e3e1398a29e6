//! Extremely randomized trees (Geurts, Ernst & Wehenkel 2006).
