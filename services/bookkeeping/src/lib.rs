//! Marker bookkeeping (skeleton; being written).
