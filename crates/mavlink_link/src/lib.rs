//! mavlink_link (work in progress).
