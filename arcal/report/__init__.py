"""Reports: self-contained HTML with plots and pictures, and JSON."""
