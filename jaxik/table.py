"""The runs table's vocabulary: setting columns (both directions) and metric columns."""

from jaxik.batch._table import (
    INDICATORS,
    JOINTS6,
    JOINTS7,
    SETTING_COLUMNS,
    column_label,
    metrics_columns,
    setting_columns,
    settings_columns,
    settings_frame,
    settings_from,
    settings_from_row,
)

__all__ = ["INDICATORS", "JOINTS6", "JOINTS7", "SETTING_COLUMNS", "column_label", "metrics_columns", "setting_columns",
           "settings_columns", "settings_frame", "settings_from", "settings_from_row"]
