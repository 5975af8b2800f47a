"""Dataset: processing capture runs into 500x500 outputs and manifest.csv, the run report, export and regression."""
