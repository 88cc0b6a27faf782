//! Top-down SVG pictures of a layout and episode paths (filled in later).
