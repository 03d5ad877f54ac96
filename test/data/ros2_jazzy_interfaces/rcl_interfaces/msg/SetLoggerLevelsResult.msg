# True when succeed, false when failed.
bool successful

# Reason why the setting was either successful or a failure.
string reason
