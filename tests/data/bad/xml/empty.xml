<!-- expect: empty.xml:2: malformed XML: no element found -->
