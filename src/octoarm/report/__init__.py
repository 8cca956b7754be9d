"""The reproduction report (octoarm.report.html)."""
