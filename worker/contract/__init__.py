"""The wire contract that the worker and the service both import.

Config model, record keys, grid codec, JSON-safe numbers, run statuses, run
naming and range parsing, each written once. Torch-free by rule (a test checks
it), so the API process never loads the learning core to validate a request.
"""
