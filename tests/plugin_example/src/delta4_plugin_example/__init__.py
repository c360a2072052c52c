"""An example delta4 plugin: nothing in delta4 names it; its entry points register it."""
