"""The one test harness of the service: a real ``ugarl serve`` subprocess
(:mod:`tests.support.server`), the app in-process (:mod:`tests.support.app`),
record builders (:mod:`tests.support.records`) and their pytest fixtures
(:mod:`tests.support.fixtures`)."""
