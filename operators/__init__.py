"""One module per user action; each operator reads properties, runs a core job, builds, reports."""
