"""The live web view of a running fleet: ``boxpush view`` (docs/view.md)."""
