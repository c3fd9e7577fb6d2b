//! Deterministic test models whose next-token distributions are known in closed form.
