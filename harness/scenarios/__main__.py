from harness.scenarios.runner import entry

entry()
