"""The reproduction report: the paper's figures and tables from a sweep's run folders."""
