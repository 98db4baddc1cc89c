//! Fiducial detection (being written).
