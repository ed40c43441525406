"""Where the people the robot sees will be: the predictors Stage III plans against."""
