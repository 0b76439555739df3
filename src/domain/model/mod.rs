//! Spatial models of the LFE over the argument of latitude (being written).
