"""External plants for the accuracy study: simulators and recorded runs that share no code
with dcmonitor's own."""
