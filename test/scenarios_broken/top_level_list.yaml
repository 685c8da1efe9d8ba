# Broken: the document is a list, not a mapping.
- name: broken
