# expect: top_list.yaml:2: expected a mapping at the top level
- camera
- shapes
