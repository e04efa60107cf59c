//! Exploration maths (f64): Gaussian helpers, OAC (eq. 10) and OAC2 (eq. 14, Prop. 2).
