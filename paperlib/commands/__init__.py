"""What make calls: the DAG generator, status, keep and adopt."""
