# expect: empty.yaml: scene file is empty
