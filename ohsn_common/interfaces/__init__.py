"""What every stage may import: the robot-policy interface, episode metering and truth, the
graph observation and its encoder, the fallback settings. Nothing here imports a stage."""
