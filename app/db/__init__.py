"""The system of record: SQLAlchemy models, the SQLite engine, sessions, migrations and the recording helper."""
