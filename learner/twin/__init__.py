"""The digital twin: its identification from logs, the TWIN file, the fit's data and figure."""
