//! HTML report of a result folder (to be written).
