"""The operator's side of fineseek: connections, workflow steps, MCAP recording, reports,
and the `fineseek` command line."""
