//! GF-5B-like simulator (being written).
