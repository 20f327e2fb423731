//! safeloop
