"""softmpc service: settings, records, jobs, REST API, live view and CLI around :mod:`core`."""
