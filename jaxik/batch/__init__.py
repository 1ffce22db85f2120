"""The batch layer: ``run_batch`` (rows as a runs table), the table's columns, and replays of rows."""
